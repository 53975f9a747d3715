"""The GCS's mocap subscription (``Bus.mocap_poses``, :class:`gcs.adapters.bus.MocapPoses`):
its loop blocks in zenoh's own channel, a pose wakes it and is stamped on our clock as
it arrives, a deadline wakes it when nothing comes (a timer thread's session-local
sample), and what is not one of our bodies' poses is dropped and counted. Two real
sessions over loopback TCP (a mocap and the GCS), a third as a stranger.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest

from gcs.adapters.bus import Bus, ZenohSettings
from gcs.adapters.schemas import DriveCmd, MocapPose, encode

pytestmark = pytest.mark.timeout(60)

DEP = "poses"
BODIES = ("ugv1", "uav1")
MS = 1_000_000


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pose(body: str, seq: int) -> MocapPose:
    return MocapPose(t_ns=time.monotonic_ns(), seq=seq, body=body, position_m=(1.0, 2.0, 0.5),
                     quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), tracking_valid=True, frame_bodies=2)


@pytest.fixture
def buses():
    """(gcs bus, its MocapPoses, a mocap bus connected to it), the route up."""
    ep = f"tcp/127.0.0.1:{_free_port()}"
    with Bus(ZenohSettings(listen=(ep,)), deployment=DEP, node="gcs") as gcs, \
            Bus(ZenohSettings(listen=(), connect=(ep,)), deployment=DEP, node="mocap") as mocap:  # fmt: skip
        poses = gcs.mocap_poses(BODIES, depth=32)
        pub = mocap.publisher(mocap.keys.mocap_pose("uav1"), MocapPose, express=True)
        end = time.monotonic() + 10.0
        while not poses.take():  # the route is up once a probe arrives
            assert time.monotonic() < end, "no pose reached the GCS"
            pub.put(_pose("uav1", 0))
            time.sleep(0.05)
        time.sleep(0.05)
        poses.take()
        yield gcs, poses, mocap, ep


def test_a_pose_wakes_the_waiting_loop_stamped_as_it_arrives(buses):
    gcs, poses, mocap, _ = buses
    pub = mocap.publisher(mocap.keys.mocap_pose("ugv1"), MocapPose, express=True)
    sent: list[int] = []

    def later():
        time.sleep(0.3)
        sent.append(time.monotonic_ns())
        pub.put(_pose("ugv1", 7))

    th = threading.Thread(target=later)
    th.start()
    t0 = time.monotonic_ns()
    got = poses.wait(t0 + 5_000 * MS)  # far: only the pose can end this wait
    t1 = time.monotonic_ns()
    th.join()
    assert [(p.body, p.seq) for _, p in got] == [("ugv1", 7)]
    # Stamped on our clock, after the put and before wait() returned; the wait lasted
    # as long as the pose took, not the deadline's 5 s.
    assert sent[0] < got[0][0] <= t1
    assert t1 - t0 < 2_000 * MS
    assert poses.wakes == 0
    assert poses.received["ugv1"] == 1


def test_a_deadline_wakes_the_loop_when_no_pose_comes(buses):
    _, poses, _, _ = buses
    t0 = time.monotonic_ns()
    assert poses.wait(t0 + 80 * MS) == []
    dt = time.monotonic_ns() - t0
    assert 80 * MS <= dt < 1_000 * MS, dt / MS
    assert poses.wakes == 1


def test_an_earlier_deadline_is_kept_while_the_timer_waits_for_a_later_one(buses):
    """A pose ends a wait whose deadline is 3 s off, with the timer still asleep toward
    it; the next wait's 50 ms deadline must wake the loop at 50 ms, not at 3 s (the
    partial-frame wait after a watchdog-long one)."""
    _, poses, mocap, _ = buses
    pub = mocap.publisher(mocap.keys.mocap_pose("uav1"), MocapPose, express=True)
    threading.Timer(0.2, pub.put, args=(_pose("uav1", 3),)).start()
    t0 = time.monotonic_ns()
    assert [p.seq for _, p in poses.wait(t0 + 3_000 * MS)] == [3]
    t1 = time.monotonic_ns()
    assert poses.wait(t1 + 50 * MS) == []
    dt = time.monotonic_ns() - t1
    assert 50 * MS <= dt < 1_000 * MS, dt / MS


def test_what_is_not_our_bodies_pose_is_dropped_and_counted(buses):
    """A stranger on the network: a pose of a body we do not fly, a pose on one body's
    key claiming another, bytes that are no pose, a wrong encoding; and a put on the
    wake key, which only wakes the loop. None of them reaches the loop as a pose, each
    is counted where it belongs, and our own pose after them still does."""
    gcs, poses, _, ep = buses
    k = gcs.keys
    with Bus(ZenohSettings(listen=(), connect=(ep,)), deployment=DEP, node="stranger") as st:
        s = st.session
        s.put(k.mocap_pose("intruder"), encode(_pose("intruder", 1)), encoding=MocapPose.encoding())
        s.put(k.mocap_pose("uav1"), encode(_pose("ugv1", 2)), encoding=MocapPose.encoding())  # the UGV's pose on uav1's key
        s.put(k.mocap_pose("uav1"), b"{not json", encoding=MocapPose.encoding())
        s.put(k.mocap_pose("ugv1"), encode(_pose("ugv1", 3)), encoding=DriveCmd.encoding())
        s.put(k.mocap_pose("ugv1"), encode(_pose("ugv1", 4)), encoding=MocapPose.encoding())  # a good one, last
        got: list = []
        end = time.monotonic_ns() + 5_000 * MS
        while not got and time.monotonic_ns() < end:
            got = poses.wait(end)
        assert [(p.body, p.seq) for _, p in got] == [("ugv1", 4)]
        assert poses.foreign == 1
        assert poses.malformed == {"ugv1": 1, "uav1": 2}

        # The wake key: the waiting loop returns at once, with nothing, long before its deadline.
        threading.Timer(0.2, s.put, args=(k.mocap_pose("_wake"), b"x")).start()
        t0 = time.monotonic_ns()
        assert poses.wait(t0 + 5_000 * MS) == []
        assert time.monotonic_ns() - t0 < 2_000 * MS
        assert poses.wakes == 0  # not our timer's
        assert poses.foreign == 1 and poses.malformed == {"ugv1": 1, "uav1": 2}


def test_closing_the_bus_stops_the_timer_thread():
    ep = f"tcp/127.0.0.1:{_free_port()}"
    with Bus(ZenohSettings(listen=(ep,)), deployment=DEP, node="gcs") as gcs:
        gcs.mocap_poses(BODIES, depth=8)
        assert any(t.name == "mocap-deadline" for t in threading.enumerate())
    assert not any(t.name == "mocap-deadline" for t in threading.enumerate())


def test_a_deadline_already_past_returns_at_once(buses):
    _, poses, _, _ = buses
    t0 = time.monotonic_ns()
    assert poses.wait(t0 - 5 * MS) == []
    assert time.monotonic_ns() - t0 < 500 * MS


class _FailingPut:
    """The timer's publisher, failing its first ``n`` puts (a fault we cannot cause
    through a healthy session)."""

    def __init__(self, real, n: int) -> None:
        self.real, self.left = real, n

    def put(self, payload) -> None:
        if self.left > 0:
            self.left -= 1
            raise RuntimeError("injected put failure")
        self.real.put(payload)

    def undeclare(self) -> None:
        self.real.undeclare()


def test_a_failing_wake_put_is_retried_not_fatal(buses):
    _, poses, _, _ = buses
    poses._wake_pub = _FailingPut(poses._wake_pub, 3)
    t0 = time.monotonic_ns()
    assert poses.wait(t0 + 50 * MS) == []
    dt = time.monotonic_ns() - t0
    assert 50 * MS <= dt < 1_000 * MS, dt / MS
    assert poses._wake_pub.left == 0 and poses.wakes == 1
    assert poses._timer.is_alive()


def test_without_its_timer_thread_wait_polls_to_the_deadline(buses):
    """Should the timer thread die, a blocked recv() would wait for a pose that may
    never come (a dead mocap: no watchdog, no failsafe): wait() polls instead."""
    _, poses, mocap, _ = buses
    with poses._cond:  # stop the timer thread as close() does, and keep the subscription
        poses._closed = True
        poses._cond.notify()
    poses._timer.join(2.0)
    poses._closed = False
    assert not poses._timer.is_alive()
    t0 = time.monotonic_ns()
    assert poses.wait(t0 + 80 * MS) == []
    dt = time.monotonic_ns() - t0
    assert 80 * MS <= dt < 1_000 * MS, dt / MS
    pub = mocap.publisher(mocap.keys.mocap_pose("uav1"), MocapPose, express=True)
    threading.Timer(0.2, pub.put, args=(_pose("uav1", 9),)).start()
    t0 = time.monotonic_ns()
    got = poses.wait(t0 + 5_000 * MS)
    assert [p.seq for _, p in got] == [9] and time.monotonic_ns() - t0 < 2_000 * MS
