"""When a mocap-triggered GCS cycle runs (gcs/gcs_node.FrameGate)."""

from gcs.processes.gcs_node import FrameGate
from gcs.adapters.schemas import MocapPose

MS = 1_000_000


def pose(body, seq, frame_bodies=0):
    return MocapPose(t_ns=seq * 8 * MS, seq=seq, body=body, position_m=(0.0, 0.0, 0.0),
                     quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), tracking_valid=True, frame_bodies=frame_bodies)


def test_complete_frame_triggers_at_its_last_arrival():
    g = FrameGate({"ugv1", "uav1"}, partial_wait_ns=2 * MS, watchdog_ns=15 * MS)
    g.take(95 * MS)
    g.offer(pose("ugv1", 1), 100 * MS)
    assert g.due(100 * MS) is None
    assert g.timeout_s(100 * MS) == 0.002  # waits at most the partial-frame time
    g.offer(pose("uav1", 1), 100 * MS + 50_000)
    assert g.due(100 * MS + 60_000) == 100 * MS + 50_000
    got = g.take(100 * MS + 60_000)
    assert [p.body for p in got] == ["ugv1", "uav1"]
    assert g.due(100 * MS + 70_000) is None


def test_partial_frame_waits_then_goes_and_watchdog_runs_without_frames():
    g = FrameGate({"ugv1", "uav1"}, partial_wait_ns=2 * MS, watchdog_ns=15 * MS)
    g.take(0)
    g.offer(pose("ugv1", 7), 10 * MS)  # uav1 occluded in frame 7
    assert g.due(11 * MS) is None
    assert g.due(12 * MS) == 12 * MS
    assert g.partial_frames == 1
    g.take(12 * MS)
    assert g.due(20 * MS) is None
    assert g.due(27 * MS) == 27 * MS  # 15 ms after the last cycle with no frame at all
    # A newer frame supersedes an incomplete older one.
    g.take(27 * MS)
    g.offer(pose("uav1", 8), 30 * MS)
    g.offer(pose("ugv1", 9), 31 * MS)
    g.offer(pose("uav1", 9), 31 * MS + 10)
    assert g.due(31 * MS + 20) == 31 * MS + 10


def test_a_body_later_than_the_partial_wait_runs_a_cycle_of_its_own_at_once():
    # gcs_node's _PARTIAL_FRAME_WAIT_NS is sized by the measured spread of a frame's
    # arrivals; a body beyond it must still reach the station, without a second wait.
    g = FrameGate({"ugv1", "uav1"}, partial_wait_ns=1 * MS, watchdog_ns=15 * MS)
    g.take(0)
    g.offer(pose("ugv1", 3), 10 * MS)
    assert g.due(11 * MS) == 11 * MS
    assert [p.body for p in g.take(11 * MS)] == ["ugv1"]
    g.offer(pose("uav1", 3), 11 * MS + 300_000)  # the same frame's late body
    # Due at once, triggered by its own arrival (the wake-up latency is measured from
    # it), and the frame is not counted partial twice.
    assert g.due(11 * MS + 320_000) == 11 * MS + 300_000
    assert g.partial_frames == 1
    assert [p.body for p in g.take(11 * MS + 320_000)] == ["uav1"]
    # The next frame is gated as usual again.
    g.offer(pose("ugv1", 4), 18 * MS)
    assert g.due(18 * MS + 10_000) is None
    g.offer(pose("uav1", 4), 18 * MS + 40_000)
    assert g.due(18 * MS + 50_000) == 18 * MS + 40_000


def test_a_mocap_restart_numbering_from_1_again_is_gated_at_once():
    # tandem mocap-bridge numbers frames from 1 after each reconnect; a restart a few
    # hundred frames in must not leave the new frames ungated (watchdog-only cycles).
    g = FrameGate({"ugv1", "uav1"}, partial_wait_ns=1 * MS, watchdog_ns=15 * MS)
    g.take(0)
    for seq, t in ((400, 10 * MS), (401, 18 * MS)):
        g.offer(pose("ugv1", seq), t)
        g.offer(pose("uav1", seq), t + 40_000)
        assert g.due(t + 50_000) == t + 40_000
        g.take(t + 50_000)
    g.offer(pose("ugv1", 1), 26 * MS)  # the bridge came back (within the watchdog)
    assert g.due(26 * MS + 10_000) is None  # waits for the frame's other body
    g.offer(pose("uav1", 1), 26 * MS + 30_000)
    assert g.due(26 * MS + 40_000) == 26 * MS + 30_000
    g.take(26 * MS + 40_000)
    g.offer(pose("ugv1", 2), 34 * MS)
    assert g.due(34 * MS + 10_000) is None


def test_a_frame_the_mocap_says_is_short_goes_without_the_partial_wait():
    """frame_bodies: the mocap published one pose for frame 5 (uav1 occluded), so the
    gate cycles on its arrival instead of 1 ms later. Said 2 and one lost on the way,
    it waits as before; a late body of the short frame still runs its own cycle."""
    g = FrameGate({"ugv1", "uav1"}, partial_wait_ns=1 * MS, watchdog_ns=15 * MS)
    g.take(0)
    g.offer(pose("ugv1", 5, frame_bodies=1), 10 * MS)
    assert g.due(10 * MS + 5_000) == 10 * MS
    assert g.partial_frames == 1
    assert [p.body for p in g.take(10 * MS + 5_000)] == ["ugv1"]
    assert g.due(10 * MS + 6_000) is None  # taken: not again
    # Said 2, only one came (the other lost in transit): the partial wait as before.
    g.offer(pose("ugv1", 6, frame_bodies=2), 18 * MS)
    assert g.due(18 * MS + 500_000) is None
    assert g.due(19 * MS) == 19 * MS and g.partial_frames == 2
    g.take(19 * MS)
    g.offer(pose("uav1", 6, frame_bodies=2), 19 * MS + 200_000)  # the late one
    assert g.due(19 * MS + 210_000) == 19 * MS + 200_000 and g.partial_frames == 2
    g.take(19 * MS + 210_000)
    # A full frame that says so is complete as ever, and not partial.
    g.offer(pose("ugv1", 7, frame_bodies=2), 26 * MS)
    assert g.due(26 * MS + 10_000) is None
    g.offer(pose("uav1", 7, frame_bodies=2), 26 * MS + 40_000)
    assert g.due(26 * MS + 50_000) == 26 * MS + 40_000 and g.partial_frames == 2
