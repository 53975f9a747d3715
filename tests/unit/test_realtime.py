"""``[realtime] priority``: the setup on the normal scheduler, then SCHED_FIFO for the
loop and the threads the setup started, inherited by those started later, never for the
viewer's or a spawned child's start, refused with one line and the run going on.
The policy is real (the kernel's, read back per thread); each case runs in a thread of
its own or a child process, so the test process's own policy is never left changed."""

import os
import subprocess
import sys
import textwrap
import threading

import pytest
from helpers import cpu_latency_writable, fifo_allowed, holds_cpu_latency, other_cpu_latency_holders

from gcs.config import ConfigError, load_config
from gcs.processes.runtime import CPU_DMA_LATENCY, cpu_latency_limit_us, normal_child, normal_scheduling, realtime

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


class _Probe(threading.Thread):
    """A thread that reports its own policy when asked, then ends when told."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.ask, self.answered, self.done = threading.Event(), threading.Event(), threading.Event()
        self.policy = None

    def run(self) -> None:
        while not self.done.is_set():
            if self.ask.wait(0.01):
                self.ask.clear()
                self.policy = _policy()
                self.answered.set()

    def read(self):
        self.answered.clear()
        self.ask.set()
        assert self.answered.wait(5)
        return self.policy

    def end(self) -> None:
        self.done.set()
        self.join(5)


@linux_only
def test_priority_zero_leaves_the_normal_scheduler():
    def body():
        before = _policy()
        with realtime(0, prog="t") as rt:
            what = rt.start()
            inside = _policy()
        return before, what, inside

    before, what, inside = _in_thread(body)
    assert what == "off" and inside == before


@needs_fifo
def test_setup_runs_normal_then_start_takes_the_loop_and_the_threads_started_since():
    def body():
        seen = {}
        old = _Probe()  # running before: numpy's BLAS pool stands for these
        old.start()
        with realtime(7, prog="t") as rt:
            setup = _Probe()  # Zenoh's runtime, a MAVLink reader: started during the setup
            setup.start()
            seen["setup_before_start"] = setup.read()
            seen["caller_before_start"] = _policy()
            with normal_scheduling():
                viewer = _Probe()  # the web server, started during the setup too
                viewer.start()
            seen["what"] = rt.start()
            seen["caller"] = _policy()
            seen["setup"], seen["viewer"], seen["old"] = setup.read(), viewer.read(), old.read()
            later = _Probe()  # a thread the loop starts: inherits
            later.start()
            seen["later"] = later.read()
            with normal_scheduling():
                late_viewer = _Probe()
                late_viewer.start()
                seen["caller_while_normal"] = _policy()
            seen["late_viewer"] = late_viewer.read()
            seen["caller_after_normal"] = _policy()
            seen["start_again"] = rt.start()
        seen["caller_after"], seen["setup_after"] = _policy(), setup.read()
        for t in (old, setup, viewer, later, late_viewer):
            t.end()
        return seen

    seen = _in_thread(body)
    fifo, normal = (os.SCHED_FIFO, 7), (os.SCHED_OTHER, 0)
    assert seen["setup_before_start"] == seen["caller_before_start"] == normal  # the setup: normal
    assert seen["what"] == seen["start_again"] == "SCHED_FIFO 7"
    assert seen["caller"] == seen["setup"] == seen["later"] == fifo
    assert seen["viewer"] == seen["late_viewer"] == normal
    assert seen["old"] == normal
    assert seen["caller_while_normal"] == normal and seen["caller_after_normal"] == fifo
    assert seen["caller_after"] == seen["setup_after"] == normal  # restored on exit


@linux_only
def test_normal_scheduling_outside_realtime_changes_nothing():
    def body():
        before = _policy()
        with normal_scheduling():
            inside = _policy()
        return before, inside, _policy()

    before, inside, after = _in_thread(body)
    assert before == inside == after


@needs_fifo
def test_a_child_spawned_from_a_fifo_thread_starts_normal_with_normal_child():
    def body():
        code = "import os; print(os.sched_getscheduler(0))"
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(3))
        try:
            plain = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
            reset = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                                   preexec_fn=normal_child)
        finally:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return int(plain.stdout), int(reset.stdout)

    plain, reset = _in_thread(body)
    assert plain == os.SCHED_FIFO  # what fork does without it
    assert reset == os.SCHED_OTHER


def _unprivileged_child(setup: str, body: str) -> tuple[list[str], str]:
    """Run ``body`` in a child without the right (``setup`` first, then, when we are
    root, nobody's uid: root's capabilities ignore limits and file modes), then print
    "went on". Returns its stdout's words and its one stderr line (asserted one)."""
    code = ("import os, sys\nfrom gcs.processes.runtime import realtime\n" + textwrap.dedent(setup)
            + "if os.geteuid() == 0:\n    os.setgroups([])\n    os.setgid(65534)\n    os.setuid(65534)\n"
            + textwrap.dedent(body) + "print('went on', flush=True)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    return p.stdout.split(), lines[0]


@linux_only
def test_refused_fifo_warns_once_and_the_process_goes_on():
    # A child without the right: RLIMIT_RTPRIO 0 and, when we are root, nobody's uid.
    out, line = _unprivileged_child("""
        import resource
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        """, """
        with realtime(20, prog="uav uav1") as rt:
            print(rt.start(), os.sched_getscheduler(0) == os.SCHED_OTHER, flush=True)
        """)
    assert out == ["refused", "True", "went", "on"]
    assert line.startswith("uav uav1: [realtime] priority = 20: SCHED_FIFO refused")
    assert "rtprio" in line and "priority = 0" in line


def test_a_priority_at_or_above_the_kernels_interrupt_threads_is_a_config_error():
    with pytest.raises(ConfigError) as e:
        load_config(None, overrides={"realtime": {"priority": 50}})
    assert e.value.key == "realtime.priority"
    with pytest.raises(ConfigError) as e:
        load_config(None, overrides={"realtime": {"priority": -1}})
    assert e.value.key == "realtime.priority"
    assert load_config(None, overrides={"realtime": {"priority": 0}}).realtime.priority == 0


# --- [realtime] cpu_dma_latency_us: the PM QoS request the GCS holds while its loop runs


@pytest.mark.skipif(not cpu_latency_writable(), reason="this user may not write /dev/cpu_dma_latency")
def test_cpu_latency_is_held_from_start_to_restore():
    me = os.getpid()
    with realtime(0, prog="t", cpu_dma_latency_us=5) as rt:
        assert not holds_cpu_latency(me) and rt.cpu_latency.outcome == "not held"  # the setup: not yet
        assert rt.start() == "off"  # no FIFO asked for: the request stands alone
        assert rt.cpu_latency.outcome == "5 us" and holds_cpu_latency(me)
        # Another test's GCS may hold one meanwhile (xdist): exact only when none did
        # before the read nor after it.
        before = other_cpu_latency_holders()
        limit = cpu_latency_limit_us()
        others = before + other_cpu_latency_holders()
        rt.start()  # again: still one request
        assert sum(1 for fd in os.listdir("/proc/self/fd")
                   if os.path.realpath(f"/proc/self/fd/{fd}") == str(CPU_DMA_LATENCY)) == 1
    assert not holds_cpu_latency(me) and rt.cpu_latency.outcome == "released"
    # The host keeps the lowest request: ours exactly when no one else holds one.
    assert limit is not None and limit <= 5
    if not others:
        assert limit == 5


def test_cpu_latency_off_opens_nothing():
    with realtime(0, prog="t", cpu_dma_latency_us=-1) as rt:
        rt.start()
        assert rt.cpu_latency.outcome == "off" and not holds_cpu_latency(os.getpid())


@pytest.mark.skipif(not CPU_DMA_LATENCY.exists(), reason="no PM QoS file (not Linux)")
@pytest.mark.skipif(os.geteuid() != 0 and cpu_latency_writable(),
                    reason="this user may write /dev/cpu_dma_latency (a udev rule) and cannot drop it")
def test_refused_cpu_latency_warns_once_and_the_process_goes_on():
    out, line = _unprivileged_child("", """
        with realtime(0, prog="tandem gcs", cpu_dma_latency_us=0) as rt:
            print(rt.start(), rt.cpu_latency.outcome, flush=True)
        """)
    assert out == ["off", "refused", "went", "on"]
    assert line.startswith("tandem gcs: [realtime] cpu_dma_latency_us = 0: /dev/cpu_dma_latency: Permission denied")
    assert "cpu_dma_latency_us = -1" in line


def test_a_cpu_latency_below_minus_one_or_over_a_second_is_a_config_error():
    for bad in (-2, 1_000_001):
        with pytest.raises(ConfigError) as e:
            load_config(None, overrides={"realtime": {"cpu_dma_latency_us": bad}})
        assert e.value.key == "realtime.cpu_dma_latency_us"
    assert load_config(None).realtime.cpu_dma_latency_us == 0


def test_a_missing_pm_qos_file_is_unavailable_not_refused(tmp_path, capsys):
    from gcs.processes.runtime import CpuLatency

    c = CpuLatency(0, prog="tandem gcs", path=tmp_path / "cpu_dma_latency")
    assert c.hold() == "unavailable"
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not on this host" in err[0] and "Run as root" not in err[0]
    c.release()
    assert c.outcome == "unavailable"
