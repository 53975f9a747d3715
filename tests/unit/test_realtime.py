"""``[realtime] priority``: SCHED_FIFO for a process's control threads, inherited by the
threads it starts, off for the viewer's, refused with one line and the run going on.
The policy is real (the kernel's, read back per thread); each case runs in a thread of
its own or a child process, so the test process's own policy is never left changed."""

import os
import subprocess
import sys
import textwrap
import threading

import pytest
from helpers import fifo_allowed

from gcs.config import ConfigError, load_config
from gcs.processes.runtime import normal_scheduling, realtime

linux_only = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="SCHED_FIFO is Linux's")


needs_fifo = pytest.mark.skipif(not fifo_allowed(), reason="this user may not take SCHED_FIFO")


def _in_thread(fn):
    box: dict = {}

    def run() -> None:
        try:
            box["value"] = fn()
        except BaseException as exc:  # re-raised in the test's thread
            box["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    t.join(10)
    assert not t.is_alive()
    if "error" in box:
        raise box["error"]
    return box["value"]


def _policy() -> tuple[int, int]:
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority


@linux_only
def test_priority_zero_leaves_the_normal_scheduler():
    def body():
        before = _policy()
        with realtime(0, prog="t") as what:
            inside = _policy()
        return before, what, inside

    before, what, inside = _in_thread(body)
    assert what == "off" and inside == before


@needs_fifo
def test_fifo_is_inherited_by_threads_started_inside_and_undone_on_exit():
    def body():
        before = _policy()
        seen = {}
        with realtime(7, prog="t") as what:
            seen["caller"] = _policy()
            child = threading.Thread(target=lambda: seen.__setitem__("child", _policy()))
            child.start()
            child.join()
            with normal_scheduling():
                viewer = threading.Thread(target=lambda: seen.__setitem__("viewer", _policy()))
                viewer.start()
                viewer.join()
                seen["caller_while_normal"] = _policy()
            seen["caller_after_normal"] = _policy()
        return before, what, seen, _policy()

    before, what, seen, after = _in_thread(body)
    assert what == "SCHED_FIFO 7"
    assert seen["caller"] == (os.SCHED_FIFO, 7)
    assert seen["child"] == (os.SCHED_FIFO, 7)  # Zenoh's runtime, the MAVLink readers
    assert seen["viewer"] == (os.SCHED_OTHER, 0)  # the web server's threads
    assert seen["caller_while_normal"] == (os.SCHED_OTHER, 0)
    assert seen["caller_after_normal"] == (os.SCHED_FIFO, 7)
    assert after == before == (os.SCHED_OTHER, 0)


@linux_only
def test_normal_scheduling_outside_realtime_changes_nothing():
    def body():
        before = _policy()
        with normal_scheduling():
            inside = _policy()
        return before, inside, _policy()

    before, inside, after = _in_thread(body)
    assert before == inside == after


@linux_only
def test_refused_fifo_warns_once_and_the_process_goes_on():
    # A child without the right: RLIMIT_RTPRIO 0 and, when we are root, nobody's uid
    # (root's CAP_SYS_NICE ignores the limit).
    code = textwrap.dedent("""
        import os, resource, sys
        from gcs.processes.runtime import realtime
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        if os.geteuid() == 0:
            os.setgid(65534)
            os.setuid(65534)
        with realtime(20, prog="uav uav1") as what:
            print(what, os.sched_getscheduler(0) == os.SCHED_OTHER, flush=True)
        print("went on", flush=True)
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["refused", "True", "went", "on"]
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("uav uav1: [realtime] priority = 20: SCHED_FIFO refused")
    assert "rtprio" in lines[0] and "priority = 0" in lines[0]


def test_a_priority_at_or_above_the_kernels_interrupt_threads_is_a_config_error():
    with pytest.raises(ConfigError) as e:
        load_config(None, overrides={"realtime": {"priority": 50}})
    assert e.value.key == "realtime.priority"
    with pytest.raises(ConfigError) as e:
        load_config(None, overrides={"realtime": {"priority": -1}})
    assert e.value.key == "realtime.priority"
    assert load_config(None, overrides={"realtime": {"priority": 0}}).realtime.priority == 0
