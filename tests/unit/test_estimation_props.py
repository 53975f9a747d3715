"""Property tests of the estimator's plausibility gate: for arbitrary streams of stamps,
arrivals, seqs, jumps and non-finite numbers, a healthy estimate is finite and recent,
and no burst of implausible samples drags it further from the truth than the body
itself could have gone."""

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.core.estimation import REJECT_REASONS, BodyEstimator, EstimatorParams
from gcs.core.frames import quat_from_euler

P = EstimatorParams(
    position_gain=0.5,
    velocity_gain=0.1,
    gate_m=0.15,
    stale_after_s=0.5,
    max_clock_skew_s=0.05,
    max_latency_s=0.25,
    max_speed_mps=5.0,
    reinit_samples=3,
    reject_failsafe_count=20,
    reject_window_s=1.0,
)
PROPS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
EPS = 1e-6
LAT = 0.008
PERIOD = 1 / 120

anyfloat = st.floats(allow_nan=True, allow_infinity=True)
wild = st.one_of(anyfloat, st.floats(-1e3, 1e3), st.sampled_from([0.0, -0.0, 1e-300, 1e300, 1e6]))
sample_st = st.fixed_dictionaries(
    {
        "dt_s": st.one_of(st.floats(-1.0, 2.0), st.sampled_from([0.0, PERIOD, 1e-9, 3600.0, -3600.0]), anyfloat),
        "latency_s": st.one_of(st.floats(-1.0, 1.0), st.just(LAT), anyfloat, st.none()),
        "seq_step": st.one_of(st.none(), st.integers(-5000, 5000), st.just(1), st.just(2**62)),
        "position_m": st.one_of(st.tuples(wild, wild, wild), st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(0, 2))),
        "quaternion_wxyz": st.one_of(st.tuples(wild, wild, wild, wild), st.just((1.0, 0.0, 0.0, 0.0))),
        "tracking_valid": st.booleans(),
        "query_offset_s": st.one_of(st.floats(-1.0, 1.0), st.just(0.0)),
    }
)


def finite(*xs):
    return all(math.isfinite(x) for x in xs)


@PROPS
@given(samples=st.lists(sample_st, max_size=60))
def test_healthy_means_finite_and_a_recent_accepted_arrival(samples):
    est = BodyEstimator(P)
    t, frame = 100.0, 1000
    newest_accepted_arrival = -math.inf
    for s in samples:
        t = t + s["dt_s"] if math.isfinite(s["dt_s"]) else s["dt_s"]
        if s["seq_step"] is not None:
            frame = max(0, frame + s["seq_step"])
        seq = None if s["seq_step"] is None else frame
        arrival = None if s["latency_s"] is None else t + s["latency_s"]
        ok = est.update(t, s["position_m"], s["quaternion_wxyz"], tracking_valid=s["tracking_valid"],
                        arrival_s=arrival, seq=seq)
        if ok:
            newest_accepted_arrival = max(newest_accepted_arrival, t if arrival is None else arrival)
        if not math.isfinite(t):
            t = 100.0  # keep the stream going after a garbage stamp
            continue
        tq = (t if arrival is None or not math.isfinite(arrival) else arrival) + s["query_offset_s"]
        e = est.estimate(tq)
        if e.healthy:
            assert finite(*e.position_m, *e.velocity_mps, e.roll_rad, e.pitch_rad, e.yaw_rad, e.yaw_rate_radps)
            assert -EPS <= e.age_s <= P.stale_after_s
            assert -EPS <= tq - newest_accepted_arrival <= P.stale_after_s
            assert math.sqrt(sum(v * v for v in e.velocity_mps)) <= P.max_speed_mps + 1e-9
    # Every sample is counted exactly once: taken, or rejected for one reason.
    c = est.counters
    assert c["accepted"] + sum(c[r] for r in REJECT_REASONS) == len(samples)


attack_st = st.one_of(
    # Stamped in the future beyond the skew, anywhere.
    st.tuples(st.just("future"), st.floats(P.max_clock_skew_s + 1e-3, 1e5), st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-50, 50))),
    # A pose jumped by more than the gate (a marker swap, a spoofed body).
    st.tuples(st.just("jump"), st.floats(1.5 * P.gate_m, 100.0), st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))),
    # Stamped too late for its arrival.
    st.tuples(st.just("late"), st.floats(P.max_latency_s + 1e-3, 1e5), st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-50, 50))),
)
event_st = st.one_of(
    st.tuples(st.just("truth")),
    st.tuples(st.just("gap"), st.floats(0.0, 1.5)),  # the real body unseen for a while
    st.tuples(st.just("attack"), st.integers(1, 30), attack_st),
)


@PROPS
@given(
    v_truth=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-0.3, 0.3)),
    events=st.lists(event_st, min_size=1, max_size=40),
)
def test_bursts_never_drag_the_estimate_beyond_the_bodys_reach(v_truth, events):
    est = BodyEstimator(P)
    vt = math.sqrt(sum(c * c for c in v_truth))

    def truth(t):
        return tuple(v_truth[i] * t for i in range(3))

    q = quat_from_euler(0.0, 0.0, 0.3)
    t, seq = 0.0, 0
    for _ in range(120):  # converge on the truth first
        t += PERIOD
        seq += 1
        assert est.update(t, truth(t), q, arrival_s=t + LAT, seq=seq)
    t_truth = t  # exposure of the newest true sample

    for ev in events:
        if ev[0] == "truth":
            t += PERIOD
            seq += 1
            if est.update(t, truth(t), q, arrival_s=t + LAT, seq=seq):
                t_truth = t
        elif ev[0] == "gap":
            t += ev[1]
        else:
            _, n, (kind, size, direction) = ev
            for i in range(n):
                # Inside the next truth period, at up to 1 kHz.
                ta = t + (i + 1) * min(1e-3, PERIOD / (n + 1))
                seq_a = seq + 10 * (i + 1)
                if kind == "future":
                    est.update(ta + LAT + size, direction, q, arrival_s=ta + LAT, seq=seq_a)
                elif kind == "late":
                    est.update(ta - size, direction, q, arrival_s=ta + LAT, seq=seq_a)
                else:
                    d = math.sqrt(sum(c * c for c in direction))
                    if d < 1e-6:
                        continue
                    off = tuple(size * c / d for c in direction)
                    est.update(ta, tuple(truth(ta)[k] + off[k] for k in range(3)), q, arrival_s=ta + LAT, seq=seq_a)
        tq = t + LAT
        e = est.estimate(tq)
        if e.healthy:
            err = math.sqrt(sum((e.position_m[k] - truth(tq)[k]) ** 2 for k in range(3)))
            # The body (<= max_speed) and the truth (vt) may each have moved since we last
            # saw the truth; beyond that (and the gate) no sample may pull the estimate.
            assert err <= (P.max_speed_mps + vt) * (tq - t_truth) + P.gate_m + 1e-6, (err, tq - t_truth)
