"""Per-body fusion of motion-capture poses: filtered position, velocity, yaw and yaw rate.

An alpha-beta filter per axis (and on the unwrapped yaw), run at each sample's own
exposure time, so latency and jitter do not bend the velocity estimate; the estimate is
then predicted forward to the time the controllers need it.

A sender's stamp and frame number are checked, never trusted alone (ARCHITECTURE.md,
"Safety invariants"). In the order applied, a sample is rejected and counted when

- ``invalid``: tracking lost, a non-finite or absurd number, a degenerate quaternion;
- ``future``: stamped more than ``max_clock_skew_s`` after its own arrival (on the
  receiver's clock) - a real frame cannot arrive before it was exposed;
- ``late``: stamped more than ``max_latency_s`` before its arrival, or not newer than
  the sample the filter already holds (too late to use);
- ``seq``: a frame number that repeats or steps back (a big step back,
  ``_SEQ_RESTART_FRAMES`` or more, is a mocap restart: such a sample is not rejected
  for its seq, it can only be adopted through re-acquisition below). A jump forward is
  allowed (frames drop) and counted in ``seq_gaps``;
- ``jump``: an innovation beyond ``gate_m``, or a displacement from the last accepted
  sample that the body could not make at ``max_speed_mps`` (plus ``gate_m`` for noise).

A rejected sample is never adopted alone. The filter re-initialises only from
``reinit_samples`` consecutive candidates (samples with a plausible stamp that failed
only the jump or restart rule) that are consistent with each other (implied speed under
``max_speed_mps``) and with the body's last known motion: each lies within
``max_speed_mps * elapsed + gate_m`` of the position predicted from the last accepted
state. So a run of outliers, however long, cannot drag the estimate further than the
body itself could have gone.

Freshness is judged by ARRIVAL: ``estimate(t_s)`` is healthy only when the newest
accepted sample arrived within ``stale_after_s`` before ``t_s`` (never after it). Many
rejections in a short window (``reject_failsafe_count`` within ``reject_window_s``)
make the body :meth:`BodyEstimator.suspicious`: someone or something is feeding
implausible poses, and the mission fails safe on it.

Pure: no clock is read; every time is an argument, on the caller's clock.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

from gcs.core.frames import euler_from_quat, wrap_pi

# A frame number this far below the newest accepted one is a restart of the mocap
# system (its counter started again), not a reordered frame.
_SEQ_RESTART_FRAMES = 1000
# Positions beyond this are no lab's: rejected so arithmetic stays far from overflow.
_MAX_ABS_POSITION_M = 1.0e5
_MAX_ABS_TIME_S = 1e9
"""Stamps and arrival times beyond +-1e9 s (31 years of uptime) are invalid."""
# A unit quaternion's squared norm is 1; mocap sends normalised ones. Far off is garbage.
_QUAT_NORM2_RANGE = (0.5, 2.0)
# Yaw rate bound of the filter (a fast quadrotor yaws at ~3 rad/s).
_MAX_YAW_RATE_RADPS = 4.0 * math.pi
# Rounding between the arrival and the query of the same instant (ns -> s) is not age.
_AGE_EPS_S = 1.0e-6

REJECT_REASONS = ("rejected_invalid", "rejected_future", "rejected_late", "rejected_seq", "rejected_jump")


@dataclass(frozen=True, kw_only=True)
class EstimatorParams:
    """Names match ``[estimation]`` in the config (units in the names)."""

    position_gain: float
    """alpha: share of the position innovation taken per sample."""
    velocity_gain: float
    """beta: share of the innovation / dt taken into the velocity per sample."""
    gate_m: float
    """Innovation gate: a larger innovation is an outlier (a marker swap)."""
    stale_after_s: float
    """A body whose newest accepted sample arrived longer ago than this is stale."""
    max_clock_skew_s: float
    """A stamp may lead its own arrival by at most this (clock skew between hosts)."""
    max_latency_s: float
    """A stamp may lag its own arrival by at most this; older is too late to use."""
    max_speed_mps: float
    """Fastest the body can move; faster implied motion is rejected, never adopted."""
    reinit_samples: int
    """Consecutive mutually consistent candidates needed to re-initialise the filter."""
    reject_failsafe_count: int
    """This many implausible samples within ``reject_window_s`` make the body suspicious."""
    reject_window_s: float


class BodyEstimate(NamedTuple):
    t_s: float
    """The time this estimate is predicted to."""
    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    yaw_rate_radps: float
    age_s: float
    """Time since the ARRIVAL of the newest accepted sample (receiver's clock)."""
    healthy: bool


class _Candidate(NamedTuple):
    t_s: float
    arrival_s: float
    seq: int | None
    position_m: tuple[float, float, float]
    rpy: tuple[float, float, float]


def _dist(a, b) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


def _clamp_norm(v: list[float], limit: float) -> list[float]:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n > limit:
        s = limit / n
        return [v[0] * s, v[1] * s, v[2] * s]
    return v


class BodyEstimator:
    """Step signature: ``update(t_exposure_s, position_m, quaternion_wxyz, *,
    tracking_valid, arrival_s, seq) -> accepted``, then ``estimate(t_s) -> BodyEstimate``;
    ``counters`` and ``suspicious(t_s)`` for the station's health report and failsafe."""

    def __init__(self, params: EstimatorParams) -> None:
        self.params = params
        self._t: float | None = None  # exposure of the newest accepted sample
        self._arrival = -math.inf  # its arrival
        self._seq: int | None = None
        self._x = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self._raw = (0.0, 0.0, 0.0)  # the newest accepted sample's own position
        self._yaw = 0.0  # unwrapped
        self._yaw_rate = 0.0
        self._roll = 0.0
        self._pitch = 0.0
        self._candidates: list[_Candidate] = []
        self._reject_arrivals: deque[float] = deque()
        self.counters: dict[str, int] = {
            "accepted": 0,
            **{r: 0 for r in REJECT_REASONS},
            "reinitialised": 0,
            "seq_gaps": 0,
        }

    # Totals kept for the callers that read them.
    @property
    def accepted(self) -> int:
        return self.counters["accepted"]

    @property
    def rejected(self) -> int:
        return sum(self.counters[r] for r in REJECT_REASONS)

    @property
    def reinitialised(self) -> int:
        return self.counters["reinitialised"]

    @property
    def initialised(self) -> bool:
        return self._t is not None

    def suspicious(self, t_s: float) -> bool:
        """True while ``reject_failsafe_count`` or more implausible samples (future,
        late, seq, jump - not lost tracking, which occlusion makes normal) arrived
        within ``reject_window_s`` before ``t_s``."""
        q = self._reject_arrivals
        while q and q[0] < t_s - self.params.reject_window_s:
            q.popleft()
        return len(q) >= self.params.reject_failsafe_count

    def _reject(self, reason: str, arrival_s: float) -> bool:
        self.counters[reason] += 1
        if reason != "rejected_invalid":
            q = self._reject_arrivals
            q.append(arrival_s)
            # Bounded memory whatever the flood: only the count in the window matters.
            while len(q) > self.params.reject_failsafe_count:
                q.popleft()
        return False

    def _reset(self, c: _Candidate, velocity_mps) -> None:
        self._t = c.t_s
        self._arrival = c.arrival_s
        self._seq = c.seq
        self._x = list(c.position_m)
        self._raw = c.position_m
        self._v = _clamp_norm(list(velocity_mps), self.params.max_speed_mps)
        self._roll, self._pitch, self._yaw = c.rpy
        self._yaw_rate = 0.0
        self._candidates = []

    def update(
        self,
        t_exposure_s: float,
        position_m: tuple[float, float, float],
        quaternion_wxyz: tuple[float, float, float, float],
        *,
        tracking_valid: bool = True,
        arrival_s: float | None = None,
        seq: int | None = None,
    ) -> bool:
        """Fuse one sample; False when it was rejected (each reason counted).

        ``t_exposure_s`` is the sender's stamp, ``arrival_s`` when the sample reached us
        on our clock (None: the same clock and instant as the stamp, as in the in-process
        simulation), ``seq`` the sender's frame number (None: not checked)."""
        p = self.params
        arrival = t_exposure_s if arrival_s is None else arrival_s
        # Scalars, not generators: this runs for every body of every mocap frame.
        isfinite = math.isfinite
        try:
            px, py, pz = float(position_m[0]), float(position_m[1]), float(position_m[2])
            qw, qx, qy, qz = quaternion_wxyz
            qw, qx, qy, qz = float(qw), float(qx), float(qy), float(qz)
            finite = isfinite(t_exposure_s + arrival + px + py + pz + qw + qx + qy + qz) or all(
                map(isfinite, (t_exposure_s, arrival, px, py, pz, qw, qx, qy, qz)))
        except (TypeError, ValueError, IndexError):
            finite = False
        if not finite:
            return self._reject("rejected_invalid", arrival if isfinite(arrival) else -math.inf)
        pos = (px, py, pz)
        n2 = qw * qw + qx * qx + qy * qy + qz * qz
        if (
            not tracking_valid
            or not _QUAT_NORM2_RANGE[0] <= n2 <= _QUAT_NORM2_RANGE[1]
            or max(abs(px), abs(py), abs(pz)) > _MAX_ABS_POSITION_M
            # A monotonic clock in seconds never gets near this; beyond it the filter's
            # arithmetic (x + v dt, differences of huge times) loses every digit.
            or max(abs(t_exposure_s), abs(arrival)) > _MAX_ABS_TIME_S
        ):
            return self._reject("rejected_invalid", arrival)
        # --- the stamp, against our own clock
        lead = t_exposure_s - arrival
        if lead > p.max_clock_skew_s:
            return self._reject("rejected_future", arrival)
        if -lead > p.max_latency_s:
            return self._reject("rejected_late", arrival)
        n = math.sqrt(n2)
        roll, pitch, yaw = euler_from_quat((qw / n, qx / n, qy / n, qz / n))
        if self._t is None:
            # Nothing known yet: the first plausible sample is all there is. (A wrong
            # first sample is left through re-acquisition as the true ones keep coming.)
            self._reset(_Candidate(t_exposure_s, arrival, seq, pos, (roll, pitch, yaw)), (0.0, 0.0, 0.0))
            self.counters["accepted"] += 1
            return True
        dt = t_exposure_s - self._t
        if dt <= 0.0:
            # Late, duplicated or reordered: the filter has already moved past it.
            return self._reject("rejected_late", arrival)
        restart = False
        if seq is not None and self._seq is not None:
            if seq <= self._seq - _SEQ_RESTART_FRAMES:
                restart = True
            elif seq <= self._seq:
                return self._reject("rejected_seq", arrival)
            elif seq > self._seq + 1:
                self.counters["seq_gaps"] += 1
        x, v = self._x, self._v
        xp0, xp1, xp2 = x[0] + v[0] * dt, x[1] + v[1] * dt, x[2] + v[2] * dt
        r0, r1, r2 = px - xp0, py - xp1, pz - xp2
        w0, w1, w2 = self._raw
        jumped = (
            math.sqrt(r0 * r0 + r1 * r1 + r2 * r2) > p.gate_m
            # _dist(pos, self._raw), written out (every sample passes here)
            or math.sqrt((px - w0) ** 2 + (py - w1) ** 2 + (pz - w2) ** 2) > p.max_speed_mps * dt + p.gate_m
        )
        if restart or jumped:
            cand = _Candidate(t_exposure_s, arrival, seq, pos, (roll, pitch, yaw))
            if self._reacquire(cand, [xp0, xp1, xp2], dt):
                return True
            return self._reject("rejected_seq" if restart and not jumped else "rejected_jump", arrival)
        if self._candidates:
            self._candidates = []
        a, b = p.position_gain, p.velocity_gain
        self._x = [xp0 + a * r0, xp1 + a * r1, xp2 + a * r2]
        v0, v1, v2 = v[0] + b * r0 / dt, v[1] + b * r1 / dt, v[2] + b * r2 / dt
        # The velocity gain over a tiny dt could kick the velocity: never beyond the body's
        # (_clamp_norm, written out).
        nv = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        if nv > p.max_speed_mps:
            k = p.max_speed_mps / nv
            v0, v1, v2 = v0 * k, v1 * k, v2 * k
        self._v = [v0, v1, v2]
        yp = self._yaw + self._yaw_rate * dt
        ry = wrap_pi(yaw - yp)
        self._yaw = yp + a * ry
        self._yaw_rate = max(-_MAX_YAW_RATE_RADPS, min(_MAX_YAW_RATE_RADPS, self._yaw_rate + b * ry / dt))
        self._roll, self._pitch = roll, pitch
        self._t = t_exposure_s
        self._arrival = max(self._arrival, arrival)
        self._raw = pos
        if seq is not None:
            self._seq = seq
        self.counters["accepted"] += 1
        return True

    def _reacquire(self, c: _Candidate, xp: list[float], dt: float) -> bool:
        """Collect ``c`` as a re-acquisition candidate; True when it completes a run of
        ``reinit_samples`` consistent ones and the filter was re-initialised on them."""
        p = self.params
        if _dist(c.position_m, xp) > p.max_speed_mps * dt + p.gate_m:
            # Farther than the body could have gone since we last saw it.
            self._candidates = []
            return False
        run = self._candidates
        if run:
            prev = run[-1]
            cdt = c.t_s - prev.t_s
            ordered = cdt > 0.0 and (c.seq is None or prev.seq is None or c.seq > prev.seq)
            if not ordered or _dist(c.position_m, prev.position_m) > p.max_speed_mps * cdt + p.gate_m:
                run.clear()  # not the same body's motion: start again from this one
        run.append(c)
        if len(run) < p.reinit_samples:
            return False
        first = run[0]
        span = c.t_s - first.t_s
        vel = [(c.position_m[i] - first.position_m[i]) / span for i in range(3)] if span > 0 else [0.0] * 3
        self._reset(c, vel)
        self.counters["reinitialised"] += 1
        self.counters["accepted"] += 1
        return True

    def estimate(self, t_s: float) -> BodyEstimate:
        """The state predicted to ``t_s`` (constant velocity from the newest sample)."""
        if self._t is None:
            nan = math.nan
            return BodyEstimate(
                t_s=t_s,
                position_m=(nan, nan, nan),
                velocity_mps=(nan, nan, nan),
                roll_rad=nan,
                pitch_rad=nan,
                yaw_rad=nan,
                yaw_rate_radps=nan,
                age_s=math.inf,
                healthy=False,
            )
        p = self.params
        age = t_s - self._arrival
        # Predict from the exposure, but never further than a fresh sample could be old:
        # a stale estimate must not run off to infinity either.
        dt = t_s - self._t
        dt = min(max(0.0, dt), p.stale_after_s + p.max_latency_s) if math.isfinite(dt) else 0.0
        x, v = self._x, self._v
        pos = (x[0] + v[0] * dt, x[1] + v[1] * dt, x[2] + v[2] * dt)
        # Positional (the fields' order): keywords cost a third more, at every query.
        return BodyEstimate(
            t_s,
            pos,
            (v[0], v[1], v[2]),
            self._roll,
            self._pitch,
            wrap_pi(self._yaw + self._yaw_rate * dt),
            self._yaw_rate,
            age,
            # A non-finite prediction is never a pose to fly on, whatever its age.
            -_AGE_EPS_S <= age <= p.stale_after_s and math.isfinite(pos[0] + pos[1] + pos[2]),
        )
