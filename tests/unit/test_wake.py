"""bus.Wake, the GCS loop's wake-up from Zenoh callbacks: a set before the wait is not
lost, sets coalesce into one wake, a wait consumes it, a set from another thread wakes a
waiter, and an unset wait returns False after its timeout."""

import threading
import time

from gcs.adapters.bus import Wake


def test_a_set_before_the_wait_is_kept_and_consumed_once():
    w = Wake()
    assert not w.is_set()
    w.set()
    w.set()  # coalesces, never raises
    assert w.is_set()
    assert w.wait(1.0) is True
    assert w.wait(0.0) is False  # consumed: the two sets were one wake
    assert not w.is_set()


def test_a_set_from_another_thread_wakes_the_waiter():
    w = Wake()
    t = threading.Timer(0.05, w.set)
    t.start()
    try:
        t0 = time.monotonic()
        assert w.wait(5.0) is True
        assert time.monotonic() - t0 < 4.0
    finally:
        t.cancel()
        t.join()


def test_an_unset_wait_times_out_and_a_negative_timeout_polls():
    w = Wake()
    t0 = time.monotonic()
    assert w.wait(0.05) is False
    assert time.monotonic() - t0 >= 0.04
    assert w.wait(-1.0) is False  # clamped to a poll, not "forever"


def test_sets_racing_from_many_threads_leave_one_wake():
    w = Wake()
    threads = [threading.Thread(target=lambda: [w.set() for _ in range(500)]) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert w.wait(0.0) is True
    assert w.wait(0.0) is False
